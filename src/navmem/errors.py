"""The one exception type navmem raises for bad input.

The CLI prints a `NavmemError` as a single line and exits with status 2; anything else is a bug
and keeps its traceback.
"""


class NavmemError(Exception):
    """Bad input: the message names the file, field or value and what was expected."""
