//! Data sets: KITTI raw and odometry layouts, users' own video folders, split files, velodyne
//! ground truth, augmentation, and the built-in synthetic driving world.
