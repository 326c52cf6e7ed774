# hexlink companion-computer daemon. See docs/operations.md ("Docker").
#
#   docker build -t hexlink .
#   docker run -d --name hexlink --network host --read-only --tmpfs /tmp \
#       -v /etc/hexlink:/etc/hexlink:ro -v hexlink-logs:/var/log/hexlink hexlink
#
# The daemon's links are outgoing by default (udpout: it sends to the simulator/flight
# controller on 14560 and to the ground station on 14550 and answers whoever replies), so
# nothing has to be published; with --network host, 127.0.0.1 in the config is the host's.
# Publish the ports (-p 14550:14550/udp ...) only for links configured as udpin.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    HEXLINK_HEALTH_FILE=/tmp/hexlink.health

RUN groupadd --system --gid 10001 hexlink \
    && useradd --system --uid 10001 --gid hexlink --no-create-home --home-dir /var/lib/hexlink \
       --shell /usr/sbin/nologin hexlink \
    && mkdir -p /etc/hexlink /var/lib/hexlink /var/log/hexlink \
    && chown hexlink:hexlink /var/lib/hexlink /var/log/hexlink

WORKDIR /src
COPY . /src
# The README's install step, unchanged.
RUN pip install . \
    && rm -rf /src

WORKDIR /var/lib/hexlink
USER hexlink

# Config: mount the host's directory read-only (-v /etc/hexlink:/etc/hexlink:ro).
VOLUME ["/var/log/hexlink"]
# 14550/udp: ground-station link (QGroundControl, MAVProxy, mavlink-router)
# 14560/udp: vehicle link (flight controller or simulator)
EXPOSE 14550/udp 14560/udp

# Unhealthy when the control loop has not touched $HEXLINK_HEALTH_FILE for 5 s.
HEALTHCHECK --interval=5s --timeout=3s --start-period=30s --retries=3 \
    CMD ["hexlink", "health", "--max-age", "5"]

ENTRYPOINT ["hexlink"]
CMD ["run", "--config", "/etc/hexlink/hexlink.toml"]
