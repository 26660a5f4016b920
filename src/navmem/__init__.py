"""navmem: vision-language navigation agents with long visual memory.

An embedded CPU simulator of procedural houses, the data pipelines of AstraNav-Memory and
Move-to-Anything, their compressed-memory and hierarchical-memory models, and a resumable
evaluation harness.
"""

__version__ = "0.1.0"
