"""Code the Keyprint services have in common: settings, database, schemas, errors."""
