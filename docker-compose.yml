# Keyprint on a farm: Postgres holds the truth, Redis carries the Celery tasks, any number of
# workers reconstruct and slice, and one printer daemon per printer owns its serial port.
#
#   docker compose up -d --build                       # postgres, redis, api, one worker
#   docker compose up -d --scale worker=4              # more workers (any number, any machine on this Redis)
#   docker compose --profile sim up -d                 # plus a simulated printer (no hardware needed)
#   docker compose --profile hardware up -d            # plus the D300 on /dev/ttyUSB0 of this host
#
# Tokens: create them once the API is up, then put the printer's in .env (KEYPRINT_PRINTER_TOKEN=...):
#   docker compose exec api keyprint tokens create --role printer --name printer-host
# See docs/deployment.md.
name: keyprint

x-keyprint-env: &keyprint-env
  KEYPRINT_DATA_DIR: /data
  KEYPRINT_DATABASE_URL: postgresql+psycopg://keyprint:${POSTGRES_PASSWORD:-keyprint}@postgres:5432/keyprint
  KEYPRINT_BROKER_URL: redis://redis:6379/0
  KEYPRINT_MAX_UPLOAD_MB: ${KEYPRINT_MAX_UPLOAD_MB:-25}

x-keyprint-image: &keyprint-image
  image: keyprint:${KEYPRINT_VERSION:-latest}
  build:
    context: .
    dockerfile: Dockerfile
  restart: unless-stopped
  init: false # tini is the image's entrypoint

# What every printer host's daemon shares; a printer service adds its name, port and device.
x-printer-daemon: &printer-daemon
  <<: *keyprint-image
  depends_on:
    api:
      condition: service_healthy
  environment:
    KEYPRINT_PRINTER_TOKEN: ${KEYPRINT_PRINTER_TOKEN:-}
  stop_grace_period: 20s # a stopped daemon cancels its print (heaters off) and reports it
  healthcheck:
    # the daemon touches its heartbeat file on every pass of its loop (at least 2 Hz)
    test: ["CMD", "python", "-c", "import os,sys,time; sys.exit(time.time() - os.path.getmtime('/tmp/daemon.alive') > 15)"]
    interval: 10s
    timeout: 5s
    retries: 3
    start_period: 20s

services:
  postgres:
    image: postgres:16-alpine
    restart: unless-stopped
    environment:
      POSTGRES_USER: keyprint
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-keyprint}
      POSTGRES_DB: keyprint
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U keyprint -d keyprint"]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 10s

  redis:
    image: redis:7-alpine
    restart: unless-stopped
    # append-only, so queued tasks survive a Redis restart
    command: ["redis-server", "--appendonly", "yes", "--save", ""]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  api:
    <<: *keyprint-image
    command: ["keyprint", "api", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      <<: *keyprint-env
    ports:
      - "${KEYPRINT_API_PORT:-8000}:8000"
    volumes:
      - artifacts:/data
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import json,sys,urllib.request; sys.exit(json.load(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4))['status'] != 'ok')"]
      interval: 10s
      timeout: 5s
      retries: 5
      start_period: 20s

  worker:
    <<: *keyprint-image
    # one process per container; scale with `--scale worker=N` (the API migrated the database first)
    command: ["keyprint", "worker", "--concurrency", "1"]
    environment:
      <<: *keyprint-env
    volumes:
      - artifacts:/data
    depends_on:
      api:
        condition: service_healthy
    stop_grace_period: 60s # let a task finish; an unfinished one is redelivered (acks_late)
    healthcheck:
      test: ["CMD-SHELL", "celery -A services.worker.celery_app inspect ping --timeout 5 -d celery@$$HOSTNAME"]
      interval: 30s
      timeout: 10s
      retries: 3
      start_period: 30s

  # A real printer: the D300 on this host's /dev/ttyUSB0. Copy this service for each further
  # printer (printer-2 on /dev/ttyUSB1, ...), or run the same service on the printer's own host
  # with KEYPRINT_API_URL pointing at the farm's API.
  printer-1:
    <<: *printer-daemon
    profiles: ["hardware"]
    command:
      - keyprint
      - printer-daemon
      - --api
      - ${KEYPRINT_API_URL:-http://api:8000}
      - --printer
      - ${KEYPRINT_PRINTER_NAME:-d300-1}
      - --port
      - /dev/ttyUSB0
      - --baud
      - "${KEYPRINT_PRINTER_BAUD:-115200}"
      - --heartbeat
      - /tmp/daemon.alive
    devices:
      - "${KEYPRINT_PRINTER_DEVICE:-/dev/ttyUSB0}:/dev/ttyUSB0"
    group_add:
      - dialout

  # A simulated Marlin printer on a pty inside the container, driven by the same daemon.
  printer-sim:
    <<: *printer-daemon
    profiles: ["sim"]
    command:
      - keyprint
      - printer-daemon
      - --api
      - http://api:8000
      - --printer
      - ${KEYPRINT_SIM_PRINTER_NAME:-sim-1}
      - --simulate
      - --sim-time-scale
      - "${KEYPRINT_SIM_TIME_SCALE:-20}"
      - --heartbeat
      - /tmp/daemon.alive

volumes:
  pgdata:
  redisdata:
  artifacts:
