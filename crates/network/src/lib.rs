//! The learned parts of anchorreg over libtorch (through `tch`): the ResNet-18
//! feature backbone, the anchor-aware attention and the GRU pose block.
