"""swapf.pipelines: the synthetic world, end-to-end runs and the ``swapf`` command line."""
