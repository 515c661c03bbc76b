"""ahc: adaptive hybrid position/force controllers (Jean & Fu) as verified standalone C.

Pipeline, top to bottom: spec -> robot -> constraint -> dynamics/laws -> emitters.
`harness` sits above this package and never the other way round.
"""

__version__ = "0.1.0"
