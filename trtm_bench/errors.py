"""The toolkit's own error for bad input.

Every error that a reader raises about a file or an argument a person gave (a malformed label file,
a corrupt shard, a checkpoint of another model) derives from `InputError`; its message names the
file, the field and what was expected. The command line prints such an error as one `error: ...`
line and exits with code 2; any other exception is a fault of the toolkit and keeps its traceback.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: a file or argument that is missing, malformed or not what the reader expects."""
