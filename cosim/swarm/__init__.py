"""The paper's math: the control law, neighbour search, matching, clustering, metrics, MSDs."""
