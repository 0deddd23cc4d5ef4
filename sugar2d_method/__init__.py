"""sugar2d: the 2D-SuGaR mesh reconstruction method as a nerfstudio plugin.

Kept import-light: nerfstudio imports the method registry through `sugar2d_method.configs`.
"""
