"""Sans-IO wire codecs: Arduino serial frames (and, later, MAVLink and Zenoh payloads)."""
