"""The compressed-memory navigator (AstraNav-Memory) on Qwen2.5-VL: everything Qwen-specific.

configuration (`AstraConfig`), modeling (`QwenNavigator`), vision (Qwen's resize rules and vision
tower), prompt and processing (prompts, tokenizer, the batch collator), memory (the streaming KV
cache), checkpoint, and tiny (offline test configs). Nothing is imported eagerly.
"""
