"""Bearer tokens and roles (fixture, technician, supervisor, admin)."""
