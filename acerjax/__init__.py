"""acerjax."""
