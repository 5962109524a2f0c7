"""The ``vista`` command: the application layer over vista_core (library), robots (assets) and
flows (orchestration). It parses arguments and calls; it does no work itself."""
