"""Chapter 7 (HTML): a parametric hand texture model, personalization from one image, a photometric loss.

The texture convention is documented in :mod:`.atlas`.
"""
