//! The networks of TC-Depth: encoders, decoders, attention, pose, the Monodepth2 teacher.
