<!-- The report's fig. 3: tilted layers v = 2(i+j)+1 (odd integers only), classified with the
     thin window [69.2, 70.8]: no voxel value falls inside it, the continuous field does. -->
<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="128"/>
    <default name="f" value="1"/>
    <default name="order" value="post"/>
    <default name="lo" value="69.2"/>
    <default name="hi" value="70.8"/>
    <integrator type="raycast" id="integrator">
        <string name="order" value="$order"/>
        <float name="samples_per_voxel" value="$f"/>
        <float name="termination" value="0"/>
        <string name="tf" value="window"/>
        <float name="tf_lo" value="$lo"/>
        <float name="tf_hi" value="$hi"/>
        <rgb name="tf_color" value="1, 1, 1"/>
        <float name="tf_alpha" value="1"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="34"/>
        <transform name="to_world">
            <lookat origin="1.4, 1.9, 3.6" target="0, 0, 0" up="0, 1, 0"/>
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
                <string name="filename" value="data/layers.vol"/>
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
