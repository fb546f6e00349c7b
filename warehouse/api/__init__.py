"""The HTTP edge: the JSON API under /api/v1 (one router per resource) and the app factory."""
