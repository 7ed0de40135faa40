<?xml version="1.0"?>
<opencv_storage>
<rvec>1.5 0.1 -0.2</rvec>
<tvec>-100.0 200.0 1500.0</tvec>
</opencv_storage>
