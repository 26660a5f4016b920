"""The `navmem <verb>` command line."""
