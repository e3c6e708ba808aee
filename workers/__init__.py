"""hcsp: workers room."""
