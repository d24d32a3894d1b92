"""lcdzoo-hog: a template third-party plugin adding OpenCV's HOG as a global descriptor."""
