"""Everything that touches bytes on a port: framing, parsing and one driver per device kind."""
