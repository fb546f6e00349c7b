"""yardscan core: what every part of the system shares.

The camera and tag model, the energy model, geodesy (WGS84 ↔ local metres, pyproj), the
atomic file writer, the flight-log format and the retry/backoff schedule. It imports none of
the other packages and needs only numpy and pyproj, so the airframe's install stays small.
"""
