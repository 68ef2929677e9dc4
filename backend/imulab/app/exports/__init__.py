"""Exports: the signed reference JSON and the formats vehicles consume (issue 8)."""
