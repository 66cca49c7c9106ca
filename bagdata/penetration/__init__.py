"""Asset-body and asset-asset penetration removal: single-layer proxy, XPBD solve, layered outfits."""
