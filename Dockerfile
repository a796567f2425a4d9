# One image for every Keyprint service: the API, the Celery workers and the printer daemons.
# Build: docker build -t keyprint .      Run a command: docker run --rm keyprint keyprint --help
FROM python:3.11-slim-bookworm

# OpenCV's headless wheel still needs libGL-free runtime bits; tini reaps the children a printer
# daemon starts (the simulator in the `sim` profile) and forwards SIGTERM so prints stop safely.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libglib2.0-0 tini \
 && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    KEYPRINT_DATA_DIR=/data

WORKDIR /app
# Dependencies first so that a code change does not reinstall them.
COPY pyproject.toml README.md ./
RUN mkdir -p shared services \
 && touch shared/__init__.py services/__init__.py \
 && pip install . \
 && pip uninstall -y keyprint
COPY shared ./shared
COPY services ./services
COPY examples ./examples
# Editable, so that data beside the code (migrations, seeds, static files) is used in place.
RUN pip install --no-deps -e .

# An unprivileged user; `dialout` owns /dev/ttyUSB* on Debian hosts, so the daemon can open the port.
RUN useradd --create-home --uid 10001 --groups dialout keyprint \
 && mkdir -p /data /spool \
 && chown keyprint:keyprint /data /spool
USER keyprint
VOLUME ["/data"]
EXPOSE 8000

ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["keyprint", "--help"]
