"""The live view: scene frames and signal records (plain data), and their Foxglove side."""
