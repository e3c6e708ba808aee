"""hcsp: sim room."""
