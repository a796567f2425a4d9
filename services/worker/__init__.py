"""Celery workers and the pure geometry cores they run (reconstruction, slicing)."""
