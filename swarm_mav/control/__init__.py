"""Pure numpy control core: no I/O, no clocks, no globals."""
