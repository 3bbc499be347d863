"""teeter: visual physical-stability prediction for block towers (Li et al., "To Fall Or Not To Fall")."""

__version__ = "0.1.0"
