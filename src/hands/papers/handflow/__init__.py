"""Chapter 6 (HandFlow): distributions of two-hand poses from one RGB image with a conditional normalizing flow.

The data contract is :mod:`hands.papers.handflow.frames`; the ψ parameterisation :mod:`.psi`; the flow :mod:`.flow`;
MultiHands annotations :mod:`.multihands`; metrics :mod:`.evaluate`; view selection :mod:`.viewselect`.
"""
