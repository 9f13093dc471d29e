"""Safety filter (issue 25); filled in below."""
