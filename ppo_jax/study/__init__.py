"""Studies: configurations x seeds packed into programs, results folders, compile processes, reports, aggregates."""
