base: base.yaml
data:
  width: 640
  height: 480
