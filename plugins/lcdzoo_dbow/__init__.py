"""DBoW: ORB features, a bag-of-binary-words vocabulary tree (DBoW2-style) and an inverted-file index."""
