<!-- Self-occlusion (figs. 14-15): a flat bright region (density 1) next to an empty one
     (density 0) whose voxels are classified with colour $empty and opacity 0. Every
     value above 0.001 is white, opacity rising linearly to 1 at value 1. -->
<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="64"/>
    <default name="f" value="4"/>
    <default name="order" value="post"/>
    <default name="empty" value="0 0 0"/>
    <integrator type="raycast" id="integrator">
        <string name="order" value="$order"/>
        <float name="samples_per_voxel" value="$f"/>
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0 $empty 0; 0.001 1 1 1 0.001; 1 1 1 1 1"/>
    </integrator>

    <sensor type="orthographic">
        <transform name="to_world">
            <scale value="0.8, 0.8, 1"/>
            <lookat origin="-1.2, 3, 0.4" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>


    <shape type="cube">
        <bsdf type="null"/>
        <transform name="to_world">
            <scale value="1"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/selfocc.vol"/>
                <!-- float32 lookups on CUDA too (its texture unit interpolates with 8-bit weights) -->
                <boolean name="accel" value="false"/>
                <transform name="to_world">
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
            <scale value="1"/>
                </transform>
            </volume>
        </medium>
    </shape>
</scene>
