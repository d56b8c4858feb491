"""Small experiments whose results back a design choice (docs/design.md)."""
