"""The FastAPI job service: routers per resource, dependencies for auth and sessions."""
