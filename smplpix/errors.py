"""The one base class of everything a user can cause.

It lives in ``smplpix``, the lowest layer, so that both packages raise it: ``scale_render``'s
:class:`~scale_render.errors.InputError` derives from it, and the CLI catches this class alone,
printing its message as one line with exit code 2. Any other exception is a bug and keeps its
traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """Something the user gave or asked for that cannot be used; the message says what and why.

    The message is one line whatever it quotes: a control character from the user's input (a
    JSON key or a flag value holding a newline) is shown escaped, as ``repr`` writes it.
    """

    def __str__(self) -> str:
        text = super().__str__()
        if text.isprintable():
            return text
        return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class RunError(UserError, ValueError):
    """A run folder or config that cannot be used as asked (the message says why)."""
