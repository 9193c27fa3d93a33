"""casml's built-in transition models beside CASML: knn_gaussian, gp, mlp_ensemble."""
