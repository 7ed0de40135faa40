<?xml version="1.0"?>
<opencv_storage>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>1000.0 0.0 960.0 0.0 1000.0 540.0 0.0 0.0 1.0</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>5</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>-0.1 0.01 0.0 0.0 0.0</data></distortion_coefficients>
</opencv_storage>
