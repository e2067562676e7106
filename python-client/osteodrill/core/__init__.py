"""The client core: errors (:mod:`.errors`), the server process and channels (:mod:`.server`),
the wire client (:mod:`.client`), progress lines (:mod:`.progress`). It imports nothing above
it and no optional dependency (import-linter checks both)."""
