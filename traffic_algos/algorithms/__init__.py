"""The algorithms: interaction terms, controllers (CV, FIFO, MVP), the plugin registry and
parameter sets."""
