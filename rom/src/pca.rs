//! pca (in progress).
