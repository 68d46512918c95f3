"""panok_cv adapters (import name ``panok_adapters``): COLMAP and mrcal. They import panok_cv; the core
never imports them (only the command line loads one, lazily, for an export or compare command)."""
