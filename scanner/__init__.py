"""yardscan scanner: the onboard daemon that turns video into the trust-graph digital twin."""
