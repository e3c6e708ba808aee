"""hcsp: api room."""
