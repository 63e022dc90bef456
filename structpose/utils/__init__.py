"""Small shared helpers: input validation, progress reporting, atomic writes, the torchrun rank."""
