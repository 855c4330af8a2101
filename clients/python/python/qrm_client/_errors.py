"""The exceptions of both backends (the native module raises these same classes)."""


class Timeout(Exception):
    """No new sample within the timeout: the plant stopped or is stalled."""


class NoPlant(RuntimeError):
    """No plant came up on the instance within the connect timeout."""


class NotOwner(RuntimeError):
    """The plant does not apply this client's commands: another client owns the source, or none does."""


class TakenOver(RuntimeError):
    """Another client took the source over (TAKE_OVER)."""


class Refused(RuntimeError):
    """The plant refused a live-tuning request; nothing changed. The message is the plant's reason."""
