"""viewer_svc: the operator's 3D page (viser), live from the bus."""
