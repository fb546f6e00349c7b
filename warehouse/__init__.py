"""The warehouse system: receives every twin, keeps the yard's history, tells what moved, and
queues what a person must verify (the JSON API and the operator's pages)."""
