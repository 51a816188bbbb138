"""Small utilities below every layer: atomic and checked files, progress bars, process pools."""
