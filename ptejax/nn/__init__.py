"""Neural-network pieces in raw JAX: layers, the transformer, the image backbone, AdamW, augmentation."""
