"""Figure reproductions."""
