"""The companion daemon: the shell around the flight core (loop, ports, config, systemd, logs)."""
