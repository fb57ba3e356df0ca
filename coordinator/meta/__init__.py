"""coordinator/meta package."""
