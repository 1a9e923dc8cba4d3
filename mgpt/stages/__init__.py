"""The training stages (Lightning modules and their data), one module per stage."""
