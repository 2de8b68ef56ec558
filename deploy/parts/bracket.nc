%
(pixelstage example part: a 3 x 2 mm plate outline with rounded corners)
(and a 1 mm bore; mm, absolute, feeds per minute)
N10 G17 G21 G90 G94
N20 G0 X0.5 Y0
N30 G1 X2.5 Y0 F60
N40 G3 X3.0 Y0.5 I0 J0.5
N50 G1 Y1.5
N60 G3 X2.5 Y2.0 R0.5
N70 G1 X0.5
N80 G3 X0 Y1.5 I0 J-0.5
N90 G1 Y0.5
N100 G3 X0.5 Y0 R0.5
N110 G0 X2.0 Y1.0        ; to the bore
N120 G2 X2.0 Y1.0 I-0.5 J0 F45 (full circle, clockwise)
N130 G0 X0 Y0
N140 M30
%
