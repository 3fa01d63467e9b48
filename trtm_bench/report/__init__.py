"""Reports: tables and figures regenerated from the pipeline's data."""
