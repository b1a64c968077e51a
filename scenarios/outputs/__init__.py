"""What the tool writes: staged, marked output directories and plain-JSON values."""
