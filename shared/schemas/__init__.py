"""Pydantic schemas the services agree on (blanks, annotations, ...)."""
