"""Everything that touches files: splat formats, cameras, images, tensors, manifests, outputs.

Modules here read and write; none of them renders, scores or refines.
"""
