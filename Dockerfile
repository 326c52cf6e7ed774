# hexlink: the companion-computer daemon (default target) and a campaign worker (--target campaign).
# See docs/operations.md ("Docker") and docs/campaigns.md.
#
#   docker build -t hexlink .                                     # the daemon, slim
#   docker run -d --name hexlink --network host --read-only --tmpfs /tmp \
#       -v /etc/hexlink:/etc/hexlink:ro -v hexlink-logs:/var/log/hexlink hexlink
#   docker build --target campaign -t hexlink-campaign .          # Dask scheduler/worker/client
#
# (podman: build with --format docker, or the OCI format drops the HEALTHCHECK.)
#
# The daemon's links are outgoing by default (udpout: it sends to the simulator/flight
# controller on 14560 and to the ground station on 14550 and answers whoever replies), so
# nothing has to be published; with --network host, 127.0.0.1 in the config is the host's.
# Publish the ports (-p 14550:14550/udp ...) only for links configured as udpin.

# ---- build: the README's `pip install .` into a venv, then strip what the daemon never imports
FROM python:3.11-slim AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/hexlink
WORKDIR /src
COPY . /src
# The README's install step, unchanged, into the venv.
RUN /opt/hexlink/bin/pip install .
# The slimming (docs/operations.md says what and why):
# - pymavlink: the daemon imports only pymavlink.dialects.v20.ardupilotmega (hexlink/link/codec.py,
#   wire.py), which imports nothing else of pymavlink: keep it and the three package __init__ files,
#   drop the MAVLink 1 dialects (dialects/v10), the other MAVLink 2 dialects, the generator, mavutil,
#   the tools and their command-line scripts;
# - lxml (pymavlink's generator's only need), pip and setuptools (nothing is installed at run time);
# - numpy's test suites; all bytecode, then compile only what is left (the root file system is
#   read-only at run time, so Python could not cache it itself).
RUN set -eu; \
    sp="$(/opt/hexlink/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')"; \
    cd "$sp/pymavlink"; \
    find . -type f ! -path ./__init__.py ! -path ./dialects/__init__.py ! -path ./dialects/v20/__init__.py \
        ! -path ./dialects/v20/ardupilotmega.py -delete; \
    find . -depth -type d -empty -delete; \
    cd "$sp"; \
    rm -rf lxml lxml-* pip pip-* setuptools setuptools-* pkg_resources _distutils_hack distutils-precedence.pth \
        numpy/*/tests numpy/tests numpy/_core/tests numpy/*/*/tests; \
    for f in /opt/hexlink/bin/*; do \
        case "$(basename "$f")" in hexlink|hexlink-sitl|python|python3|python3.11) ;; *) rm -rf "$f" ;; esac; \
    done; \
    find /opt/hexlink -name __pycache__ -type d -prune -exec rm -rf {} +; \
    /opt/hexlink/bin/python -m compileall -q -j 0 "$sp" >/dev/null; \
    /opt/hexlink/bin/hexlink check /src/config/patent-hex.toml; \
    /opt/hexlink/bin/python -c 'import hexlink.service.daemon, hexlink.link.codec, hexlink.link.wire, sitl.cli'

# ---- build-campaign: the campaign extra (Dask, matplotlib, tqdm); only bytecode of removed code stripped
FROM python:3.11-slim AS build-campaign
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python3 -m venv /opt/hexlink
WORKDIR /src
COPY . /src
RUN /opt/hexlink/bin/pip install '.[campaign]' \
    && sp="$(/opt/hexlink/bin/python -c 'import sysconfig; print(sysconfig.get_path("purelib"))')" \
    && rm -rf "$sp/pymavlink/dialects/v10" "$sp/pip" "$sp"/pip-* \
    && find /opt/hexlink -name __pycache__ -type d -prune -exec rm -rf {} + \
    && /opt/hexlink/bin/python -m compileall -q -j 0 "$sp" >/dev/null \
    && /opt/hexlink/bin/python -c 'import distributed, sitl.campaign.engine'

# ---- runtime: the shared part of both images (the non-root user, its directories)
FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/hexlink/bin:$PATH \
    HEXLINK_HEALTH_FILE=/tmp/hexlink.health
RUN groupadd --system --gid 10001 hexlink \
    && useradd --system --uid 10001 --gid hexlink --no-create-home --home-dir /var/lib/hexlink \
       --shell /usr/sbin/nologin hexlink \
    && mkdir -p /etc/hexlink /var/lib/hexlink /var/log/hexlink \
    && chown hexlink:hexlink /var/lib/hexlink /var/log/hexlink
WORKDIR /var/lib/hexlink

# ---- campaign: `dask scheduler`, `dask worker tcp://HOST:8786 --nworkers N --nthreads 1`, and the
# client `hexlink campaign SPEC --scheduler tcp://HOST:8786` (docs/campaigns.md, "In containers")
FROM runtime AS campaign
COPY --from=build-campaign /opt/hexlink /opt/hexlink
# matplotlib's cache (the campaign's plots) in the tmpfs: the home directory is read-only
ENV MPLCONFIGDIR=/tmp/matplotlib
USER hexlink
EXPOSE 8786/tcp
CMD ["dask", "worker", "--help"]

# ---- daemon (the default target: last)
FROM runtime AS daemon
COPY --from=build /opt/hexlink /opt/hexlink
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
