"""The operator's pages: server-rendered templates, an SVG yard map and a little plain JavaScript."""
