"""Visual memory: the compression tokenizer and the streaming KV-cache memory."""
