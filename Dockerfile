# koopnav service image: the HTTP API and the fit workers, with the MPC's solvers (the mpc
# extra: OSQP, DAQP, PIQP, Clarabel, CasADi + IPOPT) and no torch: MLP fits fail with a message
# naming the fix unless the image is built with EXTRAS=mpc,mlp (torch: several GB from PyPI).
#
#   docker build -t koopnav .                      # FROM python:3.11-slim
#   docker run -p 127.0.0.1:8000:8000 -v koopnav-data:/data koopnav
#
# The service binds 0.0.0.0 inside the container (the port mapping decides who reaches it) and
# auth is off unless KOOPNAV_TOKEN is set: it logs a warning saying so at start
# (docs/security.md). Map the port to 127.0.0.1, or set KOOPNAV_TOKEN, before exposing it.
#
# BASE_IMAGE: any Debian-like image with Python 3.11 (python:3.11-slim by default; a local
# debootstrap'd Debian bookworm, whose python3 is 3.11, where no registry can be reached; the
# python3-venv packages are installed when the base has no pip).
# EXTRAS=mpc,cluster (or mpc,mlp,cluster): the same image runs cluster replicas
# (KOOPNAV_REDIS_URL) and, with the command `koopnav-worker --store /data`, queue workers
# (docs/scaling.md).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG EXTRAS="mpc"
# a CA bundle for pip behind a TLS-inspecting proxy (a file mounted for the build only); unset
# by default
ARG PIP_CERT
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    KOOPNAV_STORE=/data \
    PATH=/opt/koopnav/bin:$PATH

# a bare Debian base has python3 without venv/pip; python:3.11-slim has both
RUN if ! python3 -m venv --help >/dev/null 2>&1; then \
        apt-get update && apt-get install -y --no-install-recommends python3 python3-venv \
        && rm -rf /var/lib/apt/lists/*; \
    fi \
    && python3 -m venv /opt/koopnav \
    && useradd --create-home --uid 10001 koopnav \
    && mkdir -p /data && chown koopnav:koopnav /data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY service ./service
COPY models_store ./models_store
# the service only (sim_client is not copied); checked: the solvers import, torch does not
# unless the mlp extra was asked for
RUN pip install ".${EXTRAS:+[$EXTRAS]}" \
    && python -c "import service.main, daqp, osqp, casadi" \
    && if [ "${EXTRAS#*mlp}" = "$EXTRAS" ]; then ! python -c "import torch" 2>/dev/null; fi

USER koopnav
VOLUME /data
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD python -c "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"

CMD ["koopnav-service", "--host", "0.0.0.0", "--port", "8000", "--store", "/data"]
