"""Gymnasium environments of safenav (registered in :mod:`safenav`)."""
