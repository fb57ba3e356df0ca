"""coordinator/bo package."""
