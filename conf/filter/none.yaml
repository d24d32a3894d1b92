# No post-retrieval filter: every retrieved candidate is judged.
name: none
