"""The pure core: numbers in, numbers out. No sockets, clocks, logging or config models.

Runs every control tick: :mod:`~hexlink.core.control` (the six single-axis controllers of
claim 2), :mod:`~hexlink.core.decoupler` (modules 101–110) with its saturation policy, and
:mod:`~hexlink.core.modes` (the DISARMED/IDLE/FLYING/FAILSAFE table). Built once at start:
:mod:`~hexlink.core.geometry` (B, M_rel, M_co, Map). Shared conventions:
:mod:`~hexlink.core.frames`.
"""
