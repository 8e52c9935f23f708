"""Study scripts: configurations in, result files, tables and figures out."""
