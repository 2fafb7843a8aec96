"""predsync."""
