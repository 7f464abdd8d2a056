"""Training a value model: settings and profiles, losses, sampling, the learning-rate schedule and
curriculum, the warm start, the trainer. Everything here decides the trained weights (the
training cache key hashes these modules and :mod:`neural.network`)."""
