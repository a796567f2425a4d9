"""The Keyprint services: api (FastAPI), worker (Celery + the geometry cores), printer (daemon + Marlin link)."""
