"""Offline tools that never run on the control path: ``hexlink inspect`` (report) and
``hexlink plot``."""
