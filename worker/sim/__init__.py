"""worker/sim package."""
