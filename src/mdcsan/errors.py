"""Errors that are the user's to fix: the command line prints their message on one line, with no
traceback, and exits with status 2."""


class UserError(ValueError):
    """A mistake in the user's input (a flag, a file, a task) with a message that says what to do."""
