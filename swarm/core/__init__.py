"""The base layer: errors, config helpers, keys, wire format, transport, clock, lifecycle, secure.

Nothing here imports any other part of the project (an import-linter contract checks it)."""
