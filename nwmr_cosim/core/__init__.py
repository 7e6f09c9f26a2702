"""Plumbing every job shares: errors, the math namespace (ops), atomic files (io), OS signals,
output folders and locks, sampling of random parameters, the version. Imports nothing else of the package."""
