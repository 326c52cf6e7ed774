"""The only I/O: the event loop, transports (UDP, TCP, serial), flight recorder (tlog, tick
log), logs, health file, systemd notify and signals. Thin: every decision is the core's or the
link layer's."""
