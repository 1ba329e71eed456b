"""Config overrides shared by tests that train: timm's tiny test backbone, random init, a narrow neck."""

TINY_MODEL = [
    "model.backbone.name=test_efficientnet",
    "model.backbone.pretrained=false",
    "model.backbone.freeze=0",
    "model.neck.width=16",
    "model.neck.depth=1",
    "image_size=64",
]
