"""The root of Keyprint's exceptions.

A ``UserError`` is a mistake in what someone gave us (a file, a JSON document, a name): the CLI
prints its message on one line and exits 2; the API answers 4xx with it as the JSON ``detail``.
Anything else is our fault and may show a traceback.
"""

from __future__ import annotations


class KeyprintError(Exception):
    """Base of every error Keyprint raises on purpose."""


class UserError(KeyprintError):
    """Bad input: the message names the problem and is safe to show the user."""

    status_code = 422


class NotFound(UserError):
    status_code = 404


class Conflict(UserError):
    status_code = 409
