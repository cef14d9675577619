"""Episode attempts over workers: in-process, a local process pool or Ray; the journal that makes a batch resumable."""
