from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query, Request, Response

from ..errors import FieldError, error
from ..auth.deps import AnyRole, SessionDep
from ..signing import service as signing
from .service import signer_or_503
from .standing import standing

router = APIRouter(tags=["exports"])


@router.get("/api/signing-key", summary="The public key that signs exported files",
            responses={200: {"content": {"application/json": {}, "application/x-pem-file": {}}},
                       503: error("the signing key is locked (the message says how to unlock it)")},
            description="Ed25519 public key of this workbench (generated once, kept in the database). "
                        "`format=pem` returns the PEM file for `imulab verify FILE --key KEY.pem`. The signed "
                        "bytes are the RFC 8785 canonical JSON of the document without its `signature` member; "
                        "text formats sign every byte before their last line.")
def signing_key(session: SessionDep, principal: AnyRole,
                format: Literal["json", "pem"] = Query("json", description="json or pem")):
    signer = signer_or_503(session)
    session.commit()  # a key created on first use is kept
    pem = signing.public_pem(signer.public_raw)
    if format == "pem":
        return Response(pem, media_type="application/x-pem-file",
                        headers={"Content-Disposition": 'attachment; filename="imulab-signing-key.pem"'})
    return {"algorithm": signing.ALGORITHM, "key_id": signer.key_id, "public_key_pem": pem,
            "public_key_base64": signing._b64(signer.public_raw), "public_key_hex": signer.public_raw.hex(),
            "canonicalization": signing.CANONICALIZATION,
            "text_signature_line": "<comment> imulab-signature: Ed25519 key_id=<key_id> value=<base64>; "
                                   "covers every byte before that line"}


@router.post("/api/exports/verify", summary="Check the signature of an exported file",
             description="Send the file's bytes as the request body (any content type). Checks it against every "
                         "key this workbench has used. 200 with `valid` true or false and a message; when valid, "
                         "`standing` says whether the revision is approved and in force (`verdict` current), a "
                         "draft, superseded, or unknown to this database. 422 for an "
                         "empty body.",
             responses={422: error("empty body")},
             openapi_extra={"requestBody": {"content": {"application/octet-stream": {"schema": {"type": "string",
                                                                                              "format": "binary"}}},
                                            "required": True}})
async def verify_upload(request: Request, session: SessionDep, principal: AnyRole) -> dict:
    data = await request.body()
    if not data:
        raise FieldError("body", "send the exported file's bytes as the request body; it was empty", type="missing",
                         loc=["body"])
    result = signing.verify_bytes(data, signing.public_keys(session))
    out = result.to_dict()
    # Intact is not enough to load it into a vehicle: say where the revision stands.
    out["standing"] = standing(session, data, result.document).to_dict() if result.valid else None
    return out
