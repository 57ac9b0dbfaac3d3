"""Bottom layer, importing nothing else from ``study``: the input-error type (errors), atomic file
output (atomic), reading data tables and result files (tables), provenance and the report header
(provenance), Markdown tables (report), the output schema (schema), progress display (progress) and
the figure style (plotstyle)."""
