"""Post-retrieval filters: accept or reject candidates after the search (DESIGN §3, Filters)."""
