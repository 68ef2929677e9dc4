"""Records: approval, immutability, limits per model, verdicts, certificates, fleet statistics."""
