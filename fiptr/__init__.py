"""fiptr: FipTR, the end-to-end transformer for future instance prediction, in plain PyTorch."""
