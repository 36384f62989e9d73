"""Results: typed rows, and the tables, claims and plots built from them."""
