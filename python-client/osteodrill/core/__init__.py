"""The client core: errors (:mod:`.errors`), the server process and channels (:mod:`.server`),
the wire client (:mod:`.client`) and its shared-memory data plane (:mod:`.shared`), progress
lines (:mod:`.progress`). It imports nothing above it and no optional dependency
(import-linter checks both)."""
