"""Photogrammetric estimators of the paper: DLT with IOP/EOP, affine transforms, SVD surface fit."""
from .dlt import DLTResult, dlt_solve, dlt_project, dlt_jacobian, dlt_iop, dlt_eop, dlt_decompose, \
    matrix_from_opk, opk_from_matrix, projection_matrix_from_dlt, dlt_from_projection_matrix
from .affine import AffineFit, fit_affine, fit_affine_2d, fit_affine_3d, apply_affine
from .surface import PrincipalFrame, principal_frame, ParaboloidFit, fit_hyperbolic_paraboloid

__all__ = [n for n in dir() if not n.startswith("_")]
