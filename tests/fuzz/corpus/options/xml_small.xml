<?xml version="1.0"?>
<opencv_storage>
<K>4</K>
<keyframe_mode>"every_n"</keyframe_mode>
</opencv_storage>
