"""hexlink: a control stack for fully-actuated hexarotors (patent CN102323758A)."""

__version__ = "0.1.0"
