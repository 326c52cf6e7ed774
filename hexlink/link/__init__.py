"""MAVLink without I/O: bytes in → events, actions → bytes out.

:mod:`~hexlink.link.codec` frames and parses, :mod:`~hexlink.link.signing` signs and verifies,
and one module per microservice (parameters, setpoints, …) turns messages into core events.
Nothing here opens a socket or reads a clock: the service layer passes the time in.
"""
