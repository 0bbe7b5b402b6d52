"""Study files shipped with the package (``study run --study NAME``)."""
