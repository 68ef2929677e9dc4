"""The workbench key: Ed25519 signatures over canonical JSON and text files (:mod:`.service`), the key's row (:mod:`.models`).

A lower layer (docs/architecture.md): records sign approvals with it, the audit
chain hashes canonical JSON with it, exports sign files with it; it imports
nothing of the app but ``db``, ``config`` and ``errors``.
"""
