"""Shared machinery of sb3_iobc: buffers, the recurrent fast path, the token decoder, extractors."""
