"""User-facing errors.

Anything a user can cause (a bad path, a wrong env id, a corrupt file) raises :class:`UserError`
with one line that says what is wrong and what to do. The CLI prints that line and exits non-zero;
it never shows a traceback for these.
"""


class UserError(Exception):
    """A mistake in the user's input; the message is shown as is, on one line."""

    exit_code = 2
