"""Shared test settings."""

from hypothesis import HealthCheck, settings

settings.register_profile("ci", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")

# Real PostgreSQL fixtures (postgres_server, pg_dsn, store_url) for the store backends.
from pg_support import pg_dsn, postgres_server, store_url  # noqa: E402,F401
