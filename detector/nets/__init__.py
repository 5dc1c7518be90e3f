"""The networks and what they are fed and read with: cutouts, DROW3 / DROW (T) / DR-SPAAM, regression targets,
the loss and the post-processing (torch only in models and loss)."""
