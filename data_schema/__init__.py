"""femxdem."""
