"""hcsp: league room."""
