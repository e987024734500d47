"""groundstation package."""
