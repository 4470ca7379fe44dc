"""Embedder: Frames in, backbone embeddings out (ARCHITECTURE §5)."""
