# The exotutor server: dashboard, REST/WebSocket API and the session loops, on the simulator or
# a CAN drive. Build from the repository root (the context is the whole tree):
#
#   docker build -f docker/Dockerfile -t exotutor .
#
# and run it with PostgreSQL behind a TLS proxy through docker/compose.yaml (README, "Docker"). The command is
# the same `exotutor serve` the README starts by hand; its settings are EXOTUTOR_* variables
# (docs/server.md), the secrets arrive as files (docker/entrypoint.sh).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    NUMBA_CACHE_DIR=/var/cache/exotutor/numba \
    EXOTUTOR_MODE=production \
    EXOTUTOR_HOST=0.0.0.0 \
    EXOTUTOR_PORT=8000 \
    EXOTUTOR_DATA_DIR=/var/lib/exotutor

# A user of its own: the server never runs as root.
RUN groupadd --system --gid 10001 exotutor \
 && useradd --system --uid 10001 --gid exotutor --home-dir /var/lib/exotutor --create-home \
    --shell /usr/sbin/nologin exotutor \
 && mkdir -p /var/cache/exotutor/numba

# The source stays in /opt/exotutor (an editable install): the server serves the dashboard
# from frontend/ beside its backend/ package.
WORKDIR /opt/exotutor
COPY pyproject.toml README.md ./
COPY controller controller
COPY sessions sessions
COPY backend backend
COPY frontend frontend
COPY scenarios scenarios
COPY docker/entrypoint.sh /usr/local/bin/exotutor-entrypoint
RUN pip install -e . \
 && chmod 0755 /usr/local/bin/exotutor-entrypoint

# Compile the numba kernels now (leg dynamics, the MPC's rollout, the estimators' filters)
# into NUMBA_CACHE_DIR, so the first session does not compile inside its warm-up. The cache
# stays writable by the server: on a processor unlike the build machine's numba recompiles.
RUN exotutor simulate --controller mpc --steps 2 --json > /dev/null \
 && chown -R exotutor:exotutor /var/cache/exotutor

USER exotutor
WORKDIR /var/lib/exotutor
# The 3D view listens on the container's loopback only (the server relays it at /viewer/
# behind the login): 8000 is the one port. Listening on 0.0.0.0, the server refuses to start
# without TLS or a proxy (EXOTUTOR_TLS_CERT/KEY or EXOTUTOR_BEHIND_PROXY), EXOTUTOR_TRUSTED_HOSTS
# and EXOTUTOR_SECRET_KEY: docker/compose.yaml sets them.
EXPOSE 8000
VOLUME ["/var/lib/exotutor"]

HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
  CMD ["python", "-c", "import os, sys, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('EXOTUTOR_PORT', '8000') + '/api/health', timeout=4); sys.exit(0 if r.status == 200 else 1)"]

ENTRYPOINT ["exotutor-entrypoint"]
CMD ["exotutor", "serve"]
