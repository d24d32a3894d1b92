"""Faiss indexes for dense descriptors, with the exclusion window applied inside the search."""
