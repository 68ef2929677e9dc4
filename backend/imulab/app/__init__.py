"""The workbench service: FastAPI routers -> services -> repositories -> SQLAlchemy.

One folder per domain (units, calibrations, captures, auth, audit, exports),
each with ``router`` (HTTP only), ``schemas`` (pydantic), ``models`` (tables),
``repository`` (the only code that touches the session) and ``service`` (calls
the core). One commit per request, in the service.
"""
