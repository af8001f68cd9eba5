"""Output: atomic file writing and the run log (io), the HTML writer (html), the schemas."""
