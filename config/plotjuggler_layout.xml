<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout of busdoor_ros' estimate topics (File > Load layout), for a live
     session (ROS2 Topic Subscriber) or a recorded bag; fixed arrays appear as name[i]. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="busdoor estimates">
   <Container>
    <DockSplitter orientation="-" count="4" sizes="0.2500;0.2500;0.2500;0.2500">
     <DockArea name="f0_hz [Hz]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/busdoor/left/estimate/f0_hz" color="#1f77b4"/>
       <curve name="/busdoor/left/estimate/f0_hz_ci95[0]" color="#d62728"/>
       <curve name="/busdoor/left/estimate/f0_hz_ci95[1]" color="#1ac938"/>
       <curve name="/busdoor/right/estimate/f0_hz" color="#ff7f0e"/>
       <curve name="/busdoor/right/estimate/f0_hz_ci95[0]" color="#9467bd"/>
       <curve name="/busdoor/right/estimate/f0_hz_ci95[1]" color="#17becf"/>
      </plot>
     </DockArea>
     <DockArea name="zeta [-]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/busdoor/left/estimate/zeta" color="#1f77b4"/>
       <curve name="/busdoor/left/estimate/zeta_ci95[0]" color="#d62728"/>
       <curve name="/busdoor/left/estimate/zeta_ci95[1]" color="#1ac938"/>
       <curve name="/busdoor/right/estimate/zeta" color="#ff7f0e"/>
       <curve name="/busdoor/right/estimate/zeta_ci95[0]" color="#9467bd"/>
       <curve name="/busdoor/right/estimate/zeta_ci95[1]" color="#17becf"/>
      </plot>
     </DockArea>
     <DockArea name="delay_s [s]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/busdoor/left/estimate/delay_s" color="#1f77b4"/>
       <curve name="/busdoor/left/estimate/delay_s_ci95[0]" color="#d62728"/>
       <curve name="/busdoor/left/estimate/delay_s_ci95[1]" color="#1ac938"/>
       <curve name="/busdoor/right/estimate/delay_s" color="#ff7f0e"/>
       <curve name="/busdoor/right/estimate/delay_s_ci95[0]" color="#9467bd"/>
       <curve name="/busdoor/right/estimate/delay_s_ci95[1]" color="#17becf"/>
      </plot>
     </DockArea>
     <DockArea name="held-out gap [-]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/busdoor/gap/diagnosis/gap_before" color="#1f77b4"/>
       <curve name="/busdoor/gap/diagnosis/gap_after" color="#d62728"/>
       <curve name="/busdoor/gap/diagnosis/gap_floor" color="#1ac938"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <selected_topics>
    <topic name="/busdoor/left/estimate"/>
    <topic name="/busdoor/right/estimate"/>
    <topic name="/busdoor/gap/diagnosis"/>
   </selected_topics>
  </plugin>
 </Plugins>
 <customMathEquations/>
 <snippets/>
</root>
