"""Applications built on the core: mapping a file, running a script on a file, remeshing,
pictures, and batches of files."""
