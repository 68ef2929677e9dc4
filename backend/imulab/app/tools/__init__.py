"""Tools over the whole workbench, above the domains (docs/architecture.md).

:mod:`.audit_verify` checks the audit chain, every approval's signature and every
capture's blob: it reads every domain's tables, so no domain may import it; the
routers (``GET /api/audit/verify``) and the command line (``imulab audit verify``) do.
"""
