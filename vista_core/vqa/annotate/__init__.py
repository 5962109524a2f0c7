"""Annotators: an OpenAI-compatible VLM client and a ground-truth annotator for synthetic scenes."""
