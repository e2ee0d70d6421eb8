"""KneeMKO desktop application (Qt only; asks solver/ for all the biomechanics)."""
