//! Camera geometry as tape ops: intrinsics, back-projection, projection, axis-angle → SE(3), depth
//! warping.
