"""torchtool: a batched PyTorch re-implementation of Forestier & Oudeyer's model of tool-use development.

Forestier & Oudeyer, *Overlapping Waves in Tool Use Development: a Curiosity-Driven Computational Model*, ICDL 2016.
"""

__version__ = "0.1.0"
