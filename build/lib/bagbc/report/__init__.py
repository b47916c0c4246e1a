"""Reports: Markdown with plots, from run folders and their evaluation results."""
