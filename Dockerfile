# koopnav service image: the HTTP API and the fit workers (no simulator, no torch: MLP fits
# fail with a clear error unless the image is built with EXTRAS=mlp). Built with
# EXTRAS=cluster (or mlp,cluster) the same image runs cluster replicas (KOOPNAV_REDIS_URL) and,
# with the command `koopnav-worker --store /data`, queue workers (docs/scaling.md).
FROM python:3.11-slim

ARG EXTRAS=""
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    KOOPNAV_STORE=/data

RUN useradd --create-home --uid 10001 koopnav \
    && mkdir -p /data && chown koopnav:koopnav /data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY service ./service
COPY models_store ./models_store
RUN pip install ".${EXTRAS:+[$EXTRAS]}"

USER koopnav
VOLUME /data
EXPOSE 8000

HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD python -c "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status == 200 else 1)"

CMD ["koopnav-service", "--host", "0.0.0.0", "--port", "8000", "--store", "/data"]
