"""Errors of the recording layer: one exception class, with a message that says what to do."""


class BagError(ValueError):
    """A bag cannot be written, read or recovered; the message says why and what to do."""


class MessageDefinitionError(BagError):
    """A message type's definition (``.msg``/``.idl`` file) is not installed or not understood."""
