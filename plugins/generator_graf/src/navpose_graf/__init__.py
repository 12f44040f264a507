"""navpose-generator-graf: GRAF's generative radiance field as a navpose generator.

Importing the package is cheap; the generator lives in :mod:`navpose_graf.generator`.
"""

__version__ = "0.1.0"
