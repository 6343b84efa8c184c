<!-- The report's section 3.5: a foggy tunnel (density 1, opacity $fog per voxel) with a
     bright dense block (density 200) at its far end, seen down the tunnel's axis. -->
<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="64"/>
    <default name="f" value="1"/>
    <default name="order" value="post"/>
    <default name="fog" value="0.004"/>
    <default name="compositing" value="front_to_back"/>
    <default name="bits" value="0"/>
    <default name="rounding" value="nearest"/>
    <default name="storage" value="0"/>
    <default name="encoding" value="linear"/>
    <integrator type="raycast" id="integrator">
        <string name="order" value="$order"/>
        <float name="samples_per_voxel" value="$f"/>
        <string name="compositing" value="$compositing"/>
        <integer name="accumulation_bits" value="$bits"/>
        <string name="rounding" value="$rounding"/>
        <integer name="storage_bits" value="$storage"/>
        <string name="alpha_encoding" value="$encoding"/>
        <float name="termination" value="0"/>
        <string name="tf" value="linear"/>
        <string name="tf_points" value="0 0 0 0 0; 1 0.4 0.4 0.45 $fog; 100 0.4 0.4 0.45 $fog;
                                       101 1 0.6 0.2 1; 200 1 0.6 0.2 1"/>
    </integrator>

    <sensor type="orthographic">
        <transform name="to_world">
            <scale value="0.55, 0.55, 1"/>
            <lookat origin="0, 0, 3" target="0, 0, 0" up="0, 1, 0"/>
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
            <scale value="0.25, 0.25, 1"/>
        </transform>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="data/fog.vol"/>
                <!-- float32 lookups on CUDA too (its texture unit interpolates with 8-bit weights) -->
                <boolean name="accel" value="false"/>
                <transform name="to_world">
                    <scale value="2"/>
                    <translate value="-1, -1, -1"/>
            <scale value="0.25, 0.25, 1"/>
                </transform>
            </volume>
        </medium>
    </shape>
</scene>
