"""Studies behind the CLI: the paper's reproduction and the demo."""
